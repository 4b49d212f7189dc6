"""Benchmarks that ``make bench`` runs; each returns figures for reports/bench.json."""
