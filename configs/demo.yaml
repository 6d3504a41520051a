# The demo's sweep: where does the observer-controller pair converge? The high-gain parameter
# Theta against the size of a random initial estimate error, at the paper's noise level and
# horizon (15 s, success judged on the last 5 s), with enough seeds to decide a cell against 90 %.
name: demo
base: paper.yaml
axes:
  observer.theta: [0.5, 1.0, 2.0, 4.0, 8.0]
  initial_error.magnitude: [0.1, 0.3, 1.0, 2.0]
initial_error:
  weights: [1, 1, 1, 1, 1, 1, 0.5, 0.5, 1, 1, 1, 1]   # angles phi, theta weighted by half
n_seeds: 128
seed: 1
