# The simulation study of Guisser & Medromi, section 6, with the corrections of the README.
# Every value below is also the built-in default; the file spells them out for readers.
plant:            # true vehicle: g = 9.81, m = 0.56, d = 0.21, Ix = Iy = 0.0142, Iz = 2 Ix
  g: 9.81
  m: 0.56
  d: 0.21
  Ix: 0.0142
  Iy: 0.0142
  Iz: 0.0284
  b: 2.98e-6      # rotor thrust coefficient (not given in the paper)
  kappa: 1.14e-7  # rotor drag-torque coefficient (not given in the paper)
observer:
  theta: 2.0      # high-gain parameter
  S0: 1.0         # S(0) = S0 * I (not given in the paper)
controller:
  k_xi: 10.0
  k_psi: 10.0
  poles_xi: [-2.0, -2.0, -2.0]   # (p + 2)^3 -> (lambda1, lambda2, lambda3) = (8, 12, 6)
  pole_psi: -2.0                 # (p + 2)   -> lambda4 = 2
  switching: tanh                # the paper recommends tanh(k0 sigma) over sign
  k0: 10.0
  feedback: output               # the controller uses the estimates
reference:
  kind: setpoint
  position: [2.0, 2.0, 3.0]
  yaw: 0.7853981633974483        # pi / 4
sensor:
  rate_hz: 100.0
  noise_std: 0.2                 # "Gaussian noise, mean 0, amplitude 0.2" read as std
initial:
  X0: [0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0]
  X_hat0: [0.2, 0.2, 0.2, 0.2, 0.2, 0.2, 0.1, 0.1, 0.4, 0.2, 0.2, 0.5]
sim:
  t_final: 15.0
  dt: 0.0025
  solver: rk4
metrics:
  transient: 10.0
seed: 0
