# Thesis hyper-parameters for the elevator cabin hanger task (ECH), Tables 6.2-6.5. Defaults of
# every key (and the MS-TCN, which is not from the thesis) are in params/models/; these are the
# thesis's values for this task, above those defaults.
# Where the thesis's prose and its tables disagree, the tables win: e.g. §6.1.4 says
# "dropout 0.1 and batch size 1024" for the TS-LSTM, Table 6.5 says 512 and 0.15.
task: ech
models:
  fnn:    {batch_size: 32,  epochs: 300, decay_steps: null, decay_rate: null}
  lstm1s: {batch_size: 512, epochs: 300, decay_steps: 100000, decay_rate: 0.9, dropout: 0.15, window: 3}
  lstm3s: {batch_size: 512, epochs: 300, decay_steps: 100000, decay_rate: 0.9, dropout: 0.15, window: 3}
  tslstm: {batch_size: 512, epochs: 300, decay_steps: 100000, decay_rate: 0.9, dropout: 0.15, windows: [3, 7, 12, 15]}
