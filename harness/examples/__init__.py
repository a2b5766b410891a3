"""Worked examples of methods measured through the external-renderer protocol (harness/external.py)."""
