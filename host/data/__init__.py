"""Data: the collector, recordings, the tension surface, motion and the trained region."""
