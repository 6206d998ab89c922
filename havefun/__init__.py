"""HaveFun: animatable human and hand avatars from a few unconstrained photos.

A reimplementation of HAVE-FUN (Yang et al., CVPR 2024): a drivable DMTet representation skinned by
a parametric body/hand model (Anny), optimised with few-shot reconstruction losses and score
distillation from a view-conditioned diffusion prior. See README.md and docs/.
"""

__version__ = "0.1.0"
