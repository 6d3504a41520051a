name: tune_vehicle
scenario:
  seed: 0
  plant:
    g: 9.81
    m: 0.56
    d: 0.21
    Ix: 0.0142
    Iy: 0.0142
    Iz: 0.0284
    b: 2.98e-06
    kappa: 1.14e-07
    omega_min: 0.0
    omega_max: 900.0
    motor_tau: 0.02
    drag: 0.1
    actuators: lagged
    aerodynamics: linear
  model:
    g: null
    m: null
    d: null
    Ix: null
    Iy: null
    Iz: null
    b: null
    kappa: null
  disturbance:
    force_x: 0.0
    force_y: 0.0
    force_z: 0.0
    torque_phi: 0.0
    torque_theta: 0.0
    torque_psi: 0.0
    gust_intensity: 0.25
    gust_length_scale: 20.0
    gust_airspeed: 5.0
  observer:
    theta: 2.0
    S0: 1.0
    ekf_accel_noise: 0.3
    ekf_angular_accel_noise: 0.03
    ekf_measurement_noise: 0.02
    ekf_initial_std: 0.3
    kind: riccati
  controller:
    poles_xi:
    - -2.0
    - -2.0
    - -2.0
    pole_psi: -2.0
    lambda_xi: null
    lambda_psi: null
    k_xi: 10.0
    k_psi: 10.0
    k0: 10.0
    k2_xi: 10.0
    k2_psi: 10.0
    pole_integral_xi: -1.0
    pole_integral_psi: -1.0
    state_feedback_twin: false
    switching: tanh
    kind: smc
    feedback: output
  reference:
    position:
    - 2.0
    - 2.0
    - 3.0
    yaw: 0.7853981633974483
    radius: 1.0
    angular_rate: 0.5
    climb_rate: 0.1
    yaw_rate: 0.0
    kind: setpoint
  sensor:
    noise_std: 0.2
    attitude_noise_std: null
    rate_hz: 100.0
    sample_and_hold: false
  initial:
    X0:
    - 0.0
    - 0.0
    - 0.0
    - 0.0
    - 0.0
    - 0.0
    - 0.0
    - 0.0
    - 0.0
    - 0.0
    - 0.0
    - 0.0
    X_hat0:
    - 0.2
    - 0.2
    - 0.2
    - 0.2
    - 0.2
    - 0.2
    - 0.1
    - 0.1
    - 0.4
    - 0.2
    - 0.2
    - 0.5
  sim:
    t_final: 15.0
    dt: 0.0025
    rtol: null
    atol: null
    precision: 64
    solver: rk4
  metrics:
    transient: 10.0
    position_band: 0.1
    yaw_band: 0.05
    tilt_limit: 1.3962634015954636
    thrust_min_fraction: 0.01
    state_bound: 1000000.0
    position_tol: 0.05
    position_noise_factor: 0.5
    yaw_tol: 0.02
    yaw_noise_factor: 0.25
    estimation_tol: 0.05
    estimation_noise_factor: 0.75
    tilt_max: 1.0471975511965976
initial_error:
  magnitude:
    uniform:
    - 0.0
    - 0.5
  weights:
  - 1.0
  - 1.0
  - 1.0
  - 1.0
  - 1.0
  - 1.0
  - 0.5
  - 0.5
  - 1.0
  - 1.0
  - 1.0
  - 1.0
randomize:
  plant.m:
    uniform:
    - 0.9
    - 1.1
    relative: true
  plant.Ix:
    uniform:
    - 0.9
    - 1.1
    relative: true
  plant.Iy:
    uniform:
    - 0.9
    - 1.1
    relative: true
  plant.Iz:
    uniform:
    - 0.9
    - 1.1
    relative: true
free:
  observer.theta:
  - 0.5
  - 16.0
  controller.k_xi:
  - 0.5
  - 200.0
  controller.k_psi:
  - 0.5
  - 100.0
  controller.k0:
  - 0.2
  - 50.0
  controller.poles_xi:
  - -8.0
  - -0.1
  controller.pole_psi:
  - -8.0
  - -0.1
start: {}
objective:
  cost: ise_position_window
  weights:
    ise_position: 0.02
    ise_yaw: 1.0
    saturation_excess: 1.0
    control_effort: 0.01
    chattering: 0.01
  risk:
    cvar: 0.25
  divergence_penalty: 20.0
train:
  n_seeds: 32
  seed: 0
validation:
  n_seeds: 256
  seed: 100000
  every: 5
  patience: 6
test:
  n_seeds: 1024
  seed: 200000
method: adam
baseline: cmaes
optimizer:
  name: adam
  learning_rate: 0.1
  clip: 1.0
  schedule: constant
  end_factor: 0.1
  options: {}
gradient: reverse
adjoint_precision: 32
smoothing:
  k0_max: 20.0
cmaes:
  sigma0: 0.5
  seed: 1
steps: 150
checkpoint_every: 10
nonfinite_limit: 10
