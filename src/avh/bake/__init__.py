"""Baking: a scan's texture and geometry mapped into the body model's UV space, frame by frame."""
