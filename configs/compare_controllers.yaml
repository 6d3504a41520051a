# The paper's dynamic SMC against its rivals under model mismatch and wind: the observer and
# controller keep the paper's model (m = 0.56 kg) while the true vehicle's mass changes and a
# constant horizontal wind force pushes it. Every design sees the same noise and initial errors.
name: compare_controllers
base: paper.yaml
scenario:
  model.m: 0.56
axes:
  plant.m: [0.45, 0.5, 0.56, 0.62, 0.7]
  disturbance.force_x: [0.0, 0.25, 0.5]
variants:
  - {name: smc}                                                   # the paper's, k = 10
  - {name: smc_k30, controller.k_xi: 30.0, controller.k_psi: 30.0}
  - {name: super_twisting, controller.kind: super_twisting, controller.switching: sign}
  - {name: integral, controller.kind: integral}
n_seeds: 16
seed: 3
