"""The benchmark scripts (a package so that tests import them as ``benchmarks.<name>``; the
shared timing helpers are :mod:`benchmarks.common`). Repository tooling, not installed."""
