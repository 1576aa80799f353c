"""Flight logs: the MCAP recorder (logs.recorder) and reader (logs.reader: info, CSV export,
recovery of a truncated file)."""
