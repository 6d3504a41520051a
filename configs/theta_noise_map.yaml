# The high-gain trade-off of theta_noise.yaml (Theta against the noise level), mapped adaptively:
# points placed where the success boundary is, each decided sequentially against 50 % and 90 %.
# studies/adaptive_vs_grid.py compares it with a dense grid of the same box.
name: theta_noise_map
base: paper.yaml
adaptive:
  axes:
    observer.theta: {bounds: [0.5, 16], scale: log}
    sensor.noise_std: {bounds: [0.003, 0.3], scale: log}
  levels: [0.5, 0.9]
  confidence: 0.95
  budget: 4000
  resolution: 0.02
  initial: 32
  batch: 32
n_seeds: 8
seed: 7
