# @package _global_
# 200 iterations: about a minute a subject on 2 CPU cores (body ~60 s, hand ~40 s of CPU time). Chosen for
# the time budget; on the default subjects 300 iterations were no better (4-shot PSNR body 25.98 vs 25.57 dB,
# hand 26.07 vs 25.76 dB at 200 vs 300), i.e. longer runs mostly fit the few views harder.
optim:
  iterations: 200
