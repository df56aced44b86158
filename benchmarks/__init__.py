"""Benchmarks that print figures side by side with their peers; see each module."""
