"""Training data: frame selection (quality filter, k-means over poses) and the dataset of baked maps."""
