# The label rule's cost per window size (issue 10, point 1): the 1S-LSTM, end-aligned windows,
# trained on the end frame's label (last) or on the window's majority (the thesis), w = 3 .. 25.
#   har grid data/sim_ech --grid label_rule_windows ; har grid data/sim_ccd --grid label_rule_windows
name: label_rule_windows
models: [lstm1s]
features: [all]
splits: [thesis]
repeats: 3
variants:
  w3-last:      {window: 3, label_rule: last}
  w3-majority:  {window: 3, label_rule: majority}
  w7-last:      {window: 7, label_rule: last}
  w7-majority:  {window: 7, label_rule: majority}
  w12-last:     {window: 12, label_rule: last}
  w12-majority: {window: 12, label_rule: majority}
  w25-last:     {window: 25, label_rule: last}
  w25-majority: {window: 25, label_rule: majority}
