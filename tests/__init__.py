"""The test-suite, a package so that ``tests.reference`` (the pure-Python reference of the
model) imports from the repository root, e.g. ``python -m benches.compare_reference``."""
