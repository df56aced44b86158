"""Batch-first physics: every function works on arrays shaped (B, N, ...)."""
