# The Reach-to-Grasp data with the reach named after the cube (har label-reach-to-grasp --sized): the
# skeleton models' defaults, chosen on VALIDATION participants only (issue 21's ablation,
# benchmarks/ablation_preprocess.py; test figures were not looked at for any choice).
# Round 1 (--split operator: 12 validation recordings of the training participants, MS-TCN, causal,
# 7 epochs on every 2nd frame, seed 0): of raw, center_scale, mask, velocity, bones, hand_shape, all
# levers and trailing, `all` had the best validation frame accuracy (95.3 % against 93.8 % raw).
# Round 2 (--split operator:1: validation = every recording of one other participant, a person the
# model is not trained on, as at test; the criterion the robot's question: the cube named on
# validation, mean over 20..100 % of the reach): hand_geometry (fingertip distances in palm lengths)
# added to `all` gave MS-TCN 42.9 +- 3.3 % (3 seeds) against 37.4 % (seed 0 only); for the FNN,
# trailing with hand_geometry 44.7 +- 2.2 % against trailing 40.3 +- 1.9 and raw pixels 32.6 +- 0.4
# (3 seeds, 15 epochs). Validation on the training participants' own recordings could not tell these
# apart (78.5 against 78.6 %): it rewards fitting those people. MS-GCN takes MS-TCN's input (measured
# in round 3). Needs the hands: --features 2d_hands.
# Round 3 (operator:1, 3 seeds): the FNN without the centred positions, the neck's pixel path and the
# mask (drop:pose2d+hands2d+root; only velocities, hand shapes and the trailing window reach the net)
# 48.1 +- 2.1 % against 44.7 +- 2.2 with them and 47.5 +- 3.0 with the mask kept (a tie: the narrower
# input is kept); 40 epochs gave the same (the best epoch comes early); augmentation {mirror 0.5,
# drop_joints 0.05, speed 0.2} lowered it to 44.2 +- 3.8, class-balanced epochs (balance: true) to 45.5 +- 0.4.
# MS-TCN on the same input: 37.7 +- 7.5 (4-5 folds) against 42.9 +- 3.3: it keeps its input.
# MS-GCN on MS-TCN's input (all + hand_geometry): 40.0 +- 3.6 (3 seeds), below MS-TCN's 42.9 +- 3.3.
# Round 4: the default has never seen a left-handed reach (every participant uses the right hand); scored as
# mirror images it names 34.3 % of frames and the cube at chance. active_hand fixes that (79.1 %; 32.7-53.2 %)
# but costs validation frame accuracy (83.5 +- 1.6 against 90.7 +- 0.3), so it is not the default here;
# add it where a left-handed operator may work (README).
# Seed ensembles did not help either (members: 5 48.3 +- 1.5, members: 3 48.3 +- 0.8, at N times the cost).
# Round 5: operator calibration (har calibrate-operators, then operator_scale: each hand-geometry feature in
# the person's own usual opening, from their OTHER recordings, no label). The FNN with it: 51.7 +- 0.4 %
# against 48.1 +- 2.1 (trailing 1.0 s 48.8 +- 0.5, 0.33 s 50.2 +- 1.5: 0.67 s stays); without the body-scaled
# hand_shape (the calibrated geometry says the same in the hand's own units) 54.1 +- 1.5, and without the
# velocities too 53.9 +- 3.2: the default drops hand_shape and keeps the velocities. It costs validation frame
# accuracy (87.4 +- 0.5 against 92.2 +- 0.3 with hand_shape; 90.7 +- 0.3 uncalibrated): the FNN is the
# anticipation model, MS-TCN the segmenter. MS-TCN with operator_scale added: 47.2 +- 0.5 against 42.9 +- 3.3,
# validation frame accuracy 93.9 +- 0.2 against 93.8 +- 0.3: it takes it; MS-GCN the same, 45.9 +- 3.0 against
# 40.0 +- 3.6 (frame accuracy 93.8 +- 0.2 against 93.5 +- 0.3). All need --features 2d_hands_opcal
# of a calibrated dataset (without one: --set 'preprocess=[...]' without operator_scale, round 3's lists).
task: reach_to_grasp_sized
# The rest is params/hparams/default.yaml's (a task file replaces it): keep the two alike.
common:
  patience: 20
  n_val: 12              # validation recordings from the training participants (--split operator)
models:
  fnn:
    batch_size: 64
    epochs: 100
    preprocess: [center:neck, scale:shoulders, carry_forward, velocity, hand_geometry, operator_scale, trailing,
                 drop:pose2d+hands2d+root]
  lstm1s: {batch_size: 256, epochs: 100, window: 7}
  lstm3s: {batch_size: 256, epochs: 100, window: 7}
  tslstm: {batch_size: 256, epochs: 100}
  mstcn:
    causal: true         # the robot's question is asked live: only frames up to the one labelled
    preprocess: [center:neck, scale:shoulders, missing_mask, carry_forward, velocity, bones, hand_shape,
                 hand_geometry, operator_scale]
  msgcn:
    causal: true
    preprocess: [center:neck, scale:shoulders, missing_mask, carry_forward, velocity, bones, hand_shape,
                 hand_geometry, operator_scale]
