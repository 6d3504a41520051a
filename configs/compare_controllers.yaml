# The paper's dynamic SMC against its rivals under model mismatch and wind gusts: the observer and
# controller keep the paper's model (m = 0.56 kg) while the true vehicle's mass changes, and the
# vehicle, with a linear drag of 0.1 N s/m, flies in Dryden gusts (L = 20 m, V = 5 m/s) of growing
# intensity; neither the observer nor the controller knows of the drag or the gusts. Every design
# sees the same noise, gusts and initial errors.
name: compare_controllers
base: paper.yaml
scenario:
  model.m: 0.56
  plant.aerodynamics: linear
  plant.drag: 0.1
axes:
  plant.m: [0.45, 0.5, 0.56, 0.62, 0.7]
  disturbance.gust_intensity: [0.0, 0.25, 0.5, 1.0]
variants:
  - {name: smc}                                                   # the paper's, k = 10
  - {name: smc_k30, controller.k_xi: 30.0, controller.k_psi: 30.0}
  - {name: super_twisting, controller.kind: super_twisting, controller.switching: sign}
  - {name: integral, controller.kind: integral}
n_seeds: 16
seed: 3
