# Label rule x alignment for the window models (issue 10, point 1), on both tasks:
#   har grid data/sim_ech --grid label_rule ; har grid data/sim_ccd --grid label_rule
# end-last      the default: windows end on the scored frame and train on its label
# end-majority  the thesis (§5.4.2): trained on the window's majority label, which trails the scored frame
# center-middle offline only: the window is centred on the scored frame and trains on its label
# center-majority  the thesis's rule with centred windows (majority ~ middle frame)
# Three weight seeds on the same split: mean ± std.
name: label_rule
models: [lstm1s, lstm3s, tslstm]
features: [all]
splits: [thesis]
repeats: 3
variants:
  end-last:        {label_rule: last, align: end}
  end-majority:    {label_rule: majority, align: end}
  center-middle:   {label_rule: middle, align: center}
  center-majority: {label_rule: majority, align: center}
