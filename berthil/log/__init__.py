"""MCAP session logs: the writer, recovery and summary of a file, the report."""
