"""``vlacell eval``: a test plan (the reference's T1-T9 first) run through the cell on the twin, and scored."""
