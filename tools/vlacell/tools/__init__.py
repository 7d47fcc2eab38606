"""Command-line tools and small utility services of the ``vlacell`` command (bus check, echo, router, topics)."""
