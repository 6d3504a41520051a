# The paper's Riccati high-gain observer against the classical constant-gain high-gain observer
# (error poles at -Theta) and an extended Kalman filter on the 12-state model, each under the
# paper's SMC, over Theta and the measurement noise. The EKF has no Theta: its covariances are
# the observer.ekf_* keys, tuned once at the paper's noise, so its row is flat along Theta.
# Every design sees the same noise and initial estimate.
name: compare_observers
base: paper.yaml
axes:
  observer.theta: [1.5, 2.0, 3.0, 4.0]
  sensor.noise_std: {logspace: [0.02, 0.3, 4]}
variants:
  - {name: riccati}                                               # the paper's
  - {name: high_gain, observer.kind: high_gain}
  - {name: ekf, observer.kind: ekf}
n_seeds: 16
seed: 11
