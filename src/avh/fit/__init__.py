"""Fitting: the provided body fits refined to the scans, with one shape shared by the sequence."""
