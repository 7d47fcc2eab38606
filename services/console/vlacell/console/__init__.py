"""The operator console: one web page to watch the cell, record demonstrations by teleoperation and stop the arm."""
