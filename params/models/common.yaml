# Defaults every model starts from, below params/models/<model>.yaml, which is below the task's
# params/hparams/<task>.yaml, a profile (params/profiles/) and --set (see har_utils.models.hparams).
hparams:                 # a run's configuration: logged to MLflow and hashed into a grid cell's fingerprint
  seed: 0                # weights, dropout, shuffling (repeats: N or --seeds 0,1,2 train N of them)
  split_seed: 0          # which recordings are test and validation, independent of seed
  lr: 1.0e-3             # Adam's initial learning rate
  monitor: val_loss      # we keep the epoch best on validation loss (ModelCheckpoint save_best_only +
                         # restore_best_weights). Keras by default keeps the LAST epoch's weights, and the
                         # thesis kept its final epoch; the best-on-validation choice avoids an over-fitted
                         # final epoch and never looks at the test recording
  patience: null         # early stopping off, as in the thesis
  label_rule: last       # window label = its end frame's, the frame it is scored on (thesis: majority, §5.4.2);
                         # read by the window models
  align: end             # windows end on the scored frame (center: offline only, with label_rule: middle)
unlogged:                # training reads these as given here unless a task, profile or --set names them; only
  threads: null          # then are they logged (they were never part of a run's configuration: runs and grid
  shuffle: true          # fingerprints from before this file keep matching). threads null = 1 (train.DEFAULT_THREADS: why)
  balance: false         # true: each epoch draws its frames (windows) with replacement, every class alike often
                         # (weight 1 / its training count); frame and window models only
  members: 1             # N: a seed ensemble of N copies of the model's net(s), each from its own initial weights
                         # and shuffling, the predictor averaging their probabilities (also live); not sequence models
  augment: null          # training-time augmentation, off; e.g. {rotate_deg: 10, scale: 0.1, translate_px: 20,
                         # mirror: 0.5, drop_joints: 0.05, speed: 0.2, pose_hold_hz: [10, 30]} (har_utils.models.augment).
                         # Logged as augment.<transform> when set; evaluation and har live never augment
  preprocess: []         # skeleton preprocessing steps (har_utils.models.preprocess), e.g. [center:neck,
                         # scale:shoulders, missing_mask, carry_forward, velocity, bones, hand_shape]; saved in the model
