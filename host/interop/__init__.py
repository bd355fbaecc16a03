"""Interoperability with the tools roboticists use: MCAP and CSV files, a live view."""
