"""Offline rendering for previews, contact sheets, evaluation figures and videos."""
