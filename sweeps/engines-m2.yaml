# The batched engine: experiments/m2-best.yaml on 30 seeds, run once per engine (make engines: --engine sb3 and --engine
# batched, into runs/engines-m2-sb3/ and runs/engines-m2-batched/); results/engines.md compares their
# convergence episodes (harness analyze engines).
name: engines-m2
base: ../experiments/m2-best.yaml
mode: cells
cells: [{}]
seeds: 30
