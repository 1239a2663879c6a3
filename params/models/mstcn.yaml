# MS-TCN (Farha & Gall 2019; not from the thesis): multi-stage dilated temporal convolutions on whole
# recordings; har_utils.models.mstcn. The paper's values, constant learning rate; causal: true for live use.
model: mstcn
hparams:
  epochs: 50
  lr: 5.0e-4
  stages: 4
  layers: 10
  channels: 64
  dropout: 0.5
  smooth_weight: 0.15    # lambda of the truncated-MSE smoothing loss
  smooth_tau: 4
  causal: false
  batch_recordings: 1    # whole recordings per optimiser step
unlogged:                # constant learning rate (see common.yaml for why these are not logged unless set)
  decay_steps: null
  decay_rate: null
