# Where does the observer-controller pair converge? The high-gain parameter Theta against the
# size of the initial estimate error (random direction in the 12 states, fixed norm).
name: separation_region
base: paper.yaml
axes:
  observer.theta: [0.5, 1.0, 2.0, 4.0, 8.0]
  initial_error.magnitude: [0.1, 0.3, 1.0, 2.0]
initial_error:
  weights: [1, 1, 1, 1, 1, 1, 0.5, 0.5, 1, 1, 1, 1]   # angles phi, theta weighted by half
n_seeds: 64
seed: 1
