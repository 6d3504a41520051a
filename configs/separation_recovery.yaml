# Does output feedback recover the state-feedback loop it was designed as? Each trajectory runs
# beside its state-feedback twin (the same plant, initial state, draws; the controller fed the
# true states), over Theta (log) and the size of the plant's initial offset from the paper's start
# (a random direction in the 12 states, the estimate keeping the paper's error to it), without
# noise and at the paper's. `quadjax plot` writes RESULTS/recovery.csv and figures/recovery.png:
# P(output feedback succeeds | its twin succeeds) per cell, and the median recovery error.
name: separation_recovery
base: paper.yaml
axes:
  observer.theta: [0.5, 1.0, 2.0, 4.0, 8.0, 16.0, 32.0]
  initial_state.magnitude: [0.25, 0.5, 1.0, 2.0, 4.0]
  sensor.noise_std: [0.0, 0.2]
initial_state:
  weights: [1, 1, 1, 1, 1, 1, 0.5, 0.5, 1, 1, 1, 1]   # angles phi, theta weighted by half
scenario:
  controller: {state_feedback_twin: true}
n_seeds: 128
seed: 11
