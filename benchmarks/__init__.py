"""The benchmark scripts (a package so that tests import them as ``benchmarks.<name>``; the
shared timing helpers are :mod:`torchgpvi._bench`)."""
