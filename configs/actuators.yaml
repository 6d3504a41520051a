# The paper's design on a real vehicle: rotor speed limits and first-order motors, against the
# ideal vehicle it was designed for, on the same noise and initial errors. The controller
# knows neither (it commands thrust and torques as if delivered at once).
name: actuators
base: paper.yaml
axes:
  plant.motor_tau: [0.01, 0.02, 0.05, 0.1]
  plant.omega_max: [750.0, 900.0, 1200.0]
variants:
  - {name: ideal}
  - {name: limited, plant.actuators: limited}
  - {name: lagged, plant.actuators: lagged}
n_seeds: 16
seed: 5
