"""avh: animatable virtual humans from volumetric captures.

Bake a textured mesh sequence into a body model's UV space (texture, displacement, confidence), select
varied poses, train a network that maps a pose to both maps, and synthesize new poses.
"""

__version__ = "0.1.0"
