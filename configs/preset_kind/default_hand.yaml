# @package _global_
# The CPU default's hand (issue 18, chosen on val: docs/RESULTS.md, "Antialiasing that reaches the outline" and
# "The capped wrist, and a hand that keeps its template's shape").
# Round 3: since the rasterizer's antialiasing reaches the outline of the DMTet's sub-pixel triangles (ac508bb), the
# mask term moves the surface with its full silhouette gradient, and at the paper's weight (2) it fits the estimated
# masks' boundary error: val masked PSNR 21.75 (mask 2) -> 22.43 dB (0.25), better on 3 of 3 subjects.
# Round 4: FS-Anny-Hand's template is nearly its true surface, and every geometry update fitted the photos' noise
# (the geometry frozen at its initial fit scored best on val). The grid's displacement is not trained (lr_deform 0)
# and the SDF residual prior is 100 (was 10): val masked PSNR 22.49 -> 23.00 dB with the capped wrist, better on 3 of 3.
# Round 5: the texture smoothness term's radius 0.125 grid cells (was 0.5, ~2.5 mm on the hand's 48-cell grid, wider
# than a nail): val masked PSNR at the workflow's 200 iterations 23.49 -> 23.97 dB, better on 3 of 3; the body keeps 0.5.
# Round 10 ("... the hand's perceptual term"): LPIPS on two photos a step (the CPU preset's 1): val masked PSNR at
# 4 / 8 photos 24.79 -> 25.04 / 24.66 -> 25.34 dB, better on 6 of 6 at each, so 8 photos no longer fall below 4;
# 2 photos 24.40 -> 24.51 (about +20 % CPU a step at 4 photos). Round 11, a second seed: 24.73 -> 24.96 (5 of 6) at 4
# photos, 24.61 -> 25.33 (6 of 6) at 8.
# The paper preset keeps the paper's weights (configs/subject/hand.yaml).
loss:
  perceptual_images: 2
  mask: 0.25
  sdf_residual: 100.0
  tex_smooth_radius: 0.125
optim:
  lr_deform: 0.0
