# The region of convergence in four dimensions, mapped adaptively: the high-gain parameter Theta
# and the switching gain k_xi (both log), the triple pole of the position sliding dynamics
# (p - pole)^3 (linear: poles are negative) and the size of a random initial estimate error,
# at the paper's noise and 15 s horizon. A grid of 12 values an axis would be 20 736 cells.
name: region_4d
base: paper.yaml
adaptive:
  axes:
    observer.theta: {bounds: [0.5, 8], scale: log}
    controller.k_xi: {bounds: [3, 60], scale: log}
    controller.poles_xi: {bounds: [-4.5, -0.5]}
    initial_error.magnitude: {bounds: [0.05, 2.0], scale: log}
  levels: [0.5, 0.9]
  confidence: 0.95
  budget: 40000
  resolution: 0.03
  initial: 128
  batch: 64
initial_error:
  weights: [1, 1, 1, 1, 1, 1, 0.5, 0.5, 1, 1, 1, 1]   # angles phi, theta weighted by half
n_seeds: 8
seed: 11
