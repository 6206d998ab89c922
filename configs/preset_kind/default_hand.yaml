# @package _global_
# The CPU default's hand (issue 18, round 3, chosen on val: docs/RESULTS.md, "Antialiasing that reaches the outline").
# Since the rasterizer's antialiasing reaches the outline of the DMTet's sub-pixel triangles (ac508bb), the mask
# term moves the surface with its full silhouette gradient, and at the paper's weight (2) it fits the estimated
# masks' boundary error: val masked PSNR 21.75 (mask 2) -> 22.43 dB (0.25), better on 3 of 3 subjects. The paper
# preset keeps the paper's weights (configs/subject/hand.yaml).
loss:
  mask: 0.25
