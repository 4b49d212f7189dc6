"""Reporting: tables, plots and Rerun recordings built from replay results."""
