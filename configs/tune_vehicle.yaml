# Gains for a real vehicle. The paper's observer and dynamic SMC on a quadrotor the paper's design
# never saw: first-order motors of 20 ms, rotor speeds limited to 900 rad/s (1.33x the hover
# speed), a linear drag of 0.1 N s/m, Dryden gusts of 0.25 m/s, and a mass and inertias each
# uncertain by +-10 % (drawn per seed; the controller and observer keep the nominal model). At
# the paper's noise (0.2) and on its 15 s horizon, Theta, the switching gains, k0 and the poles
# are tuned against the CVaR of the tracking cost with the rotor saturation and the control
# effort priced. Held-out plants and seeds judge the result (validation and test streams draw
# other plants than the training stream).
name: tune_vehicle
base: paper.yaml
scenario:
  plant.actuators: lagged
  plant.motor_tau: 0.02
  plant.omega_max: 900.0
  plant.aerodynamics: linear
  plant.drag: 0.1
  disturbance.gust_intensity: 0.25
randomize:
  plant.m: {uniform: [0.9, 1.1], relative: true}
  plant.Ix: {uniform: [0.9, 1.1], relative: true}
  plant.Iy: {uniform: [0.9, 1.1], relative: true}
  plant.Iz: {uniform: [0.9, 1.1], relative: true}
initial_error:
  magnitude: {uniform: [0.0, 0.5]}
  weights: [1, 1, 1, 1, 1, 1, 0.5, 0.5, 1, 1, 1, 1]
free:
  observer.theta: [0.5, 16]
  controller.k_xi: [0.5, 200]
  controller.k_psi: [0.5, 100]
  controller.k0: [0.2, 50]
  controller.poles_xi: [-8, -0.1]
  controller.pole_psi: [-8, -0.1]
objective:
  cost: ise_position_window
  weights: {ise_position: 0.02, ise_yaw: 1.0, saturation_excess: 1.0, control_effort: 0.01, chattering: 0.01}
  risk: {cvar: 0.25}
train: {n_seeds: 32, seed: 0}
validation: {n_seeds: 256, seed: 100000, every: 5, patience: 6}
test: {n_seeds: 1024, seed: 200000}
method: adam
baseline: cmaes
optimizer: {name: adam, learning_rate: 0.1, clip: 1.0}
steps: 150
