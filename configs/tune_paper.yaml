# Gain tuning on the paper's scenario (section 6: noise std 0.2 on x, y, z, psi), replacing the
# paper's "short period of fine tuning by trial and error": the observer's Theta, the switching
# gains and the poles of the sliding dynamics, against the mean integral of the squared
# position and yaw errors over noise seeds and random initial estimate errors, with the control
# effort and the torques' chattering priced (without them the switching gains run to any upper
# bound: faster is always better on an ideal vehicle). Adam with reverse-mode gradients through
# the solve (the default), raced against CMA-ES on the same budget of simulated trajectories,
# both judged on held-out seeds.
name: tune_paper
base: paper.yaml
scenario:
  sim.t_final: 10.0
  metrics.transient: 5.0
initial_error:
  magnitude: {uniform: [0.0, 0.5]}
  weights: [1, 1, 1, 1, 1, 1, 0.5, 0.5, 1, 1, 1, 1]
free:
  observer.theta: [0.5, 8]
  controller.k_xi: [1, 300]
  controller.k_psi: [1, 300]
  controller.poles_xi: [-8, -0.25]
  controller.pole_psi: [-8, -0.25]
objective: {cost: ise_position, weights: {ise_yaw: 1.0, control_effort: 1.0, chattering: 0.1}, risk: mean}
train: {n_seeds: 32, seed: 0}
validation: {n_seeds: 256, seed: 100000, every: 5, patience: 6}
test: {n_seeds: 1024, seed: 200000}
method: adam
baseline: cmaes
optimizer: {name: adam, learning_rate: 0.1, clip: 1.0}
steps: 150
