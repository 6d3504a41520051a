# The high-gain trade-off: a larger Theta forgets the initial error faster but amplifies the
# measurement noise. Theta against the noise level, both log-spaced.
name: theta_noise
base: paper.yaml
axes:
  observer.theta: {logspace: [0.25, 16.0, 7]}
  sensor.noise_std: {logspace: [0.003, 0.3, 5]}
n_seeds: 32
seed: 7
