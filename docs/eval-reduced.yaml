# The sizes docs/results.md was last generated with (hcbf eval all --config docs/eval-reduced.yaml
# --out docs): the machine was shared (other engineers' soak tests) and the session short, so the
# larger Table 3 sample is 30 seeds instead of 100, and the own scenarios and the fidelity variants
# ran with fewer seeds than their defaults (hcbf/eval/config.py: report.table3_seeds 100,
# scenarios 5 runs per cell, fidelity 10 seeds). `hcbf eval all --out docs` is the full run.
report:
  table3_seeds: 30
  note: "Reduced sizes (docs/eval-reduced.yaml): the larger Table 3 sample is 30 seeds (default 100), own scenarios 2 runs per cell, fidelity variants 2 seeds per scenario (defaults 5 and 10). Verdicts that need more seeds say so."
scenarios: {seeds: 2}
fidelity: {seeds: 2}
