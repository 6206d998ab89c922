# @package _global_
# The CPU default's body (issue 18, round 3, chosen on val: docs/RESULTS.md, "Antialiasing that reaches the outline").
# With the full silhouette gradient (ac508bb) the mask term at the paper's weight broke the thin forearms and hands
# into pieces (4 components, 1.7 % loose faces on val). Mask 0.5, the SDF residual prior 10 (the hand's) and the
# Laplacian normal term 1 (the hand's λ_lap) keep them whole: val masked PSNR 14.38 -> 14.59 dB, PSNR 22.68 -> 24.01,
# LPIPS 0.059 -> 0.038, Chamfer 1.21 -> 1.00 cm, 1.3 components. The paper preset keeps the paper's body losses
# (configs/subject/body.yaml: no Laplacian term).
loss:
  mask: 0.5
  sdf_residual: 10.0
  lap: 1.0
