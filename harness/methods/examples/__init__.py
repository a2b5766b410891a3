"""Worked examples of methods measured through the external-renderer protocol (harness/methods/external.py)."""
