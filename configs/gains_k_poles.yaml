# Switching gain k_xi against the triple pole of the position sliding dynamics (p - pole)^3.
name: gains_k_poles
base: paper.yaml
axes:
  controller.k_xi: [2.0, 5.0, 10.0, 20.0, 40.0]
  controller.poles_xi: [-0.5, -1.0, -2.0, -4.0]
n_seeds: 32
seed: 2
