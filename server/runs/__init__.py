"""Stored runs: SQLite storage, the run document, CSV/MAT exports, reports."""
