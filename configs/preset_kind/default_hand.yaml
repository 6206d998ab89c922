# @package _global_
# 200 iterations: ~100 s of CPU for the 4-shot body, ~65 s for the hand with the LPIPS-VGG perceptual loss. The
# workflow's embedded default runs 100 (workflow/config.yaml `iterations`): on val subjects with the simulated
# estimator inputs, 100 iterations beat 200 (docs/RESULTS.md, "Defaults re-checked on val"): longer runs fit
# the few noisy views harder. (An earlier check on eval subjects with exact inputs found 300 no better than 200.)
optim:
  iterations: 200
