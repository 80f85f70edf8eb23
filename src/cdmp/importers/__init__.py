"""Readers of other tools' problem files into ``cdmp.problems/v1``."""
