"""CLI commands for rendering (registered onto harness.cli.main)."""
