# FNN (thesis §5.4): Dense(F) -> Dense(F/2) -> Dense(C) on single frames; har_utils.models.nets.FNN.
# Defaults: the thesis's ECH values (Table 6.2); params/hparams/<task>.yaml overrides them per task.
# decay_steps/decay_rate: Keras ExponentialDecay, lr * rate ** (step / decay_steps) per step; null = constant.
model: fnn
hparams:
  epochs: 300
  batch_size: 32
  decay_steps: null
  decay_rate: null
