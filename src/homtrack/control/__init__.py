"""Tracking controllers: Corollary 1 (S^n)."""
