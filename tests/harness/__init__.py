"""Shared test harnesses: sample messages and episode files, repository paths, in-memory cells."""
