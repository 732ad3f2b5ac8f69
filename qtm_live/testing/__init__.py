"""Helpers for tests of qtm-live components (shipped so third-party stages can use them)."""
