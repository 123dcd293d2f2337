"""Tests of dynadepth_core.data."""
