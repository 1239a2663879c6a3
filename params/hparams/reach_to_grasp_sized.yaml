# The Reach-to-Grasp data with the reach named after the cube (har label-reach-to-grasp --sized): the
# skeleton models' defaults, chosen on VALIDATION participants only (issue 21's ablation,
# benchmarks/ablation_preprocess.py: 6 folds, each participant left out in turn, 12 validation recordings
# from the training participants; the configuration with the highest mean validation frame accuracy
# over the folds; test figures were not looked at for the choice).
# Measured for MS-TCN, causal, 7 epochs on every 2nd frame (30 fps), seed 0: of raw, center_scale, mask,
# velocity, bones, hand_shape, all levers together and trailing, `all` had the best validation accuracy
# (95.3 % against 93.8 % raw). MS-GCN takes the same input. Needs the hands: --features 2d_hands.
task: reach_to_grasp_sized
# The rest is params/hparams/default.yaml's (a task file replaces it): keep the two alike.
common:
  patience: 20
  n_val: 12              # validation recordings from the training participants (--split operator)
models:
  fnn:    {batch_size: 64,  epochs: 100}
  lstm1s: {batch_size: 256, epochs: 100, window: 7}
  lstm3s: {batch_size: 256, epochs: 100, window: 7}
  tslstm: {batch_size: 256, epochs: 100}
  mstcn:
    causal: true         # the robot's question is asked live: only frames up to the one labelled
    preprocess: [center:neck, scale:shoulders, missing_mask, carry_forward, velocity, bones, hand_shape]
  msgcn:
    causal: true
    preprocess: [center:neck, scale:shoulders, missing_mask, carry_forward, velocity, bones, hand_shape]
