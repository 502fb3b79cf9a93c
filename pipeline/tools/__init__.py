"""Checks and measures: input checks, stage validation, image metrics.
"""
