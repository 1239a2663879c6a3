# Defaults every model starts from, below params/models/<model>.yaml, which is below the task's
# params/hparams/<task>.yaml, a profile (params/profiles/) and --set (see har_utils.models.hparams).
hparams:                 # a run's configuration: logged to MLflow and hashed into a grid cell's fingerprint
  seed: 0
  lr: 1.0e-3             # Adam's initial learning rate
  monitor: val_loss      # best-on-validation weights are kept (Keras ModelCheckpoint's default)
  patience: null         # early stopping off, as in the thesis
  label_rule: majority   # window label = most frequent frame label (thesis §5.4.2); read by the window models
unlogged:                # training reads these as given here unless a task, profile or --set names them; only
  threads: null          # then are they logged (they were never part of a run's configuration: runs and grid
  shuffle: true          # fingerprints from before this file keep matching). threads null = min(2, cores)
