# The batched engine: experiments/m1.yaml on 30 seeds, run once per engine (make engines: --engine sb3 and --engine
# batched, into runs/engines-m1-sb3/ and runs/engines-m1-batched/); results/engines.md compares their
# convergence episodes (harness analyze engines).
name: engines-m1
base: ../experiments/m1.yaml
mode: cells
cells: [{}]
seeds: 30
