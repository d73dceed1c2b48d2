# A TPE search (`harness tune sweeps/tune-m2.yaml --trials 20`) around experiments/m2-best.yaml: learning rate,
# soft-update rate and shaping scale; objective the median convergence episode over the seeds.
name: tune-m2
base: ../experiments/m2-best.yaml
params:
  dqn.learning_rate: {low: 0.0001, high: 0.01, log: true}
  dqn.tau: {low: 0.005, high: 0.2, log: true}
  aids.shaping_scale: {low: 0.25, high: 4.0, log: true}
seeds: 3
set:
  budget.episodes: 100
