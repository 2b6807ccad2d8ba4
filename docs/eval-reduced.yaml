# The sizes docs/results.md was last generated with (hcbf eval all --config docs/eval-reduced.yaml
# --out docs): the machine was shared and saturated (load ~8 on 2 cores), so the larger samples
# did not fit the session. The defaults (hcbf/eval/config.py: Table 3 over 100 seeds, scenarios
# 5 runs per cell, fidelity 10 seeds and gammas 0.5/1/2/4) are the documented full run.
report:
  table3_seeds: 10
  note: "Reduced sizes (docs/eval-reduced.yaml): Table 3 at the paper's 10 seeds only, scenarios 1 run per cell, fidelity variants 1 seed per scenario and gammas 0.5 / 1 / 2. Verdicts that need more seeds say so; rerun without --config for the full sizes."
scenarios: {seeds: 1}
fidelity: {seeds: 1, gammas: [0.5, 1.0, 2.0]}
