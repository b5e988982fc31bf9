"""Command-line entry points; each is argument parsing over a library function."""
