"""A benchmark run: its plan and jobs (``execute``), the output folder, and the records."""
