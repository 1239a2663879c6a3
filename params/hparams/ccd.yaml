# Thesis hyper-parameters for the control cabinet door task (CCD), Tables 6.7-6.10, above the
# defaults in params/models/ (which also hold the MS-TCN's, not from the thesis).
# Tables win over prose (§6.2.3 says "window size of three ... batch size of 1024",
# Table 6.9 says window 12, batch 512; §6.2.4 says dropout 0.1, Table 6.10 says 0.15).
task: ccd
models:
  fnn:    {batch_size: 128, epochs: 150, decay_steps: null, decay_rate: null}
  lstm1s: {batch_size: 512, epochs: 300, decay_steps: 100000, decay_rate: 0.9, dropout: 0.1, window: 12}
  lstm3s: {batch_size: 512, epochs: 300, decay_steps: 100000, decay_rate: 0.9, dropout: 0.1, window: 12}
  tslstm: {batch_size: 512, epochs: 300, decay_steps: 100000, decay_rate: 0.9, dropout: 0.15, windows: [7, 12, 20, 25]}
