"""Data: synthetic benchmark, real-data importers, mask import, preprocessing, loader."""
