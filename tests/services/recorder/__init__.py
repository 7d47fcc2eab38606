"""Tests of the recorder service."""
