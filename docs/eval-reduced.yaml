# The sizes docs/results.md was last generated with (hcbf eval all --config docs/eval-reduced.yaml
# --out docs): the machine was shared (other engineers' soak tests) and the session short, so the
# own scenarios and the fidelity variants ran with fewer seeds than their defaults
# (hcbf/eval/config.py: scenarios 5 runs per cell, fidelity 10 seeds). Table 3 is at full size.
report:
  table3_seeds: 100
  note: "Reduced sizes (docs/eval-reduced.yaml): own scenarios 2 runs per cell, fidelity variants 3 seeds per scenario (defaults 5 and 10). Table 3 at 10 and 100 seeds as documented."
scenarios: {seeds: 2}
fidelity: {seeds: 3}
