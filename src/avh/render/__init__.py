"""Offline rendering for previews, contact sheets and evaluation figures."""
