# The paper's scenario (section 6) under 1000 sensor-noise realisations.
name: paper_seeds
base: paper.yaml
n_seeds: 1000
seed: 0
