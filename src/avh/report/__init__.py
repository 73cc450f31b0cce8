"""The HTML report of a run: what each stage did and how well, with figures."""
