"""Sweeps and multi-robot collection on Ray: an optional extra (pip install 'tendon-compliance[cluster]')."""
