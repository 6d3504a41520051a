# Model mismatch and wind: the observer and controller keep the paper's model while the true
# vehicle's mass and inertia change and a constant horizontal wind force pushes it.
name: robustness_mismatch
base: paper.yaml
scenario:
  model.m: 0.56
  model.Ix: 0.0142
  model.Iy: 0.0142
  model.Iz: 0.0284
axes:
  plant.m: [0.45, 0.56, 0.7, 0.85]
  plant.Ix: [0.0071, 0.0142, 0.0284]
  plant.Iy: [0.0071, 0.0142, 0.0284]
  plant.Iz: [0.0142, 0.0284, 0.0568]
  disturbance.force_x: [0.0, 0.25, 0.5, 1.0]
link: [[plant.Ix, plant.Iy, plant.Iz]]   # inertia scaled by 0.5, 1, 2 together
n_seeds: 16
seed: 3
