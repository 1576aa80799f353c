"""The MCAP recorder and reader, summaries, plots and replay (later issues)."""
