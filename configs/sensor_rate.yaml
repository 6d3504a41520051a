# How fast may the observer be at a given sensor rate? Theta (log, up to 64) against the sensor
# rate, the observer seeing Y(t) + n_k (the default) or the sample Y(t_k) + n_k held over the
# period, without noise and at the paper's. `quadjax plot RESULTS --certificate` puts beside each cell's
# success the local certificate: the noise-free one-period map's spectral radius at the reference
# and its decay rate ln(rho)/T (RESULTS/certificate.csv).
name: sensor_rate
base: paper.yaml
axes:
  observer.theta: [1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0]
  sensor.noise_std: [0.0, 0.2]
variants:
  - {name: 100 Hz, sensor.rate_hz: 100.0}
  - {name: 100 Hz held, sensor.rate_hz: 100.0, sensor.sample_and_hold: true}
  - {name: 50 Hz, sensor.rate_hz: 50.0}
  - {name: 50 Hz held, sensor.rate_hz: 50.0, sensor.sample_and_hold: true}
  - {name: 20 Hz, sensor.rate_hz: 20.0}
  - {name: 20 Hz held, sensor.rate_hz: 20.0, sensor.sample_and_hold: true}
pilot: false          # the paper's 2.5 ms step at every Theta (a coarser one is not checked there)
n_seeds: 32
seed: 13
