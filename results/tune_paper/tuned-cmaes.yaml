# Gains tuned by cmaes from tune_paper (validation cost 22.6264 at step 15).
# A scenario file: quadjax run tuned-cmaes.yaml, or base: tuned-cmaes.yaml in a study.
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
  omega_max: 1200.0
  motor_tau: 0.02
  drag: 0.0
  actuators: ideal
  aerodynamics: none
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
  gust_intensity: 0.0
  gust_length_scale: 20.0
  gust_airspeed: 5.0
observer:
  theta: 0.97171683247328
  S0: 1.0
  ekf_accel_noise: 0.3
  ekf_angular_accel_noise: 0.03
  ekf_measurement_noise: 0.02
  ekf_initial_std: 0.3
  kind: riccati
controller:
  poles_xi:
  - -3.7439045394995034
  - -2.0545666707423162
  - -2.189128627145305
  pole_psi: -1.091087687923224
  lambda_xi: null
  lambda_psi: null
  k_xi: 131.0474792916489
  k_psi: 2.377548085464657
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
  t_final: 10.0
  dt: 0.0025
  rtol: null
  atol: null
  precision: 64
  solver: rk4
metrics:
  transient: 5.0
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
