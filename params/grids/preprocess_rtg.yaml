# Skeleton preprocessing ablation (issue 21, step 2) on the real Reach-to-Grasp data, participants left out:
#   har grid data/rtg_sized --grid preprocess_rtg ; har grid data/rtg_phases --grid preprocess_rtg
#   (offline variant: add --set causal=false; without the hands: the raw variant with --features 2d)
# raw           the baseline: MS-TCN on the pixel x, y of the 8 body joints and both hands' 21 points
# center_scale  neck-centred, divided by the causal running median of the shoulder width; root kept
# mask          the missing-joint mask, gaps carried forward (causal)
# velocity      d/dt of every point from the real time stamps
# bones         child - parent vectors of the body's limbs and the hands' bones
# hand_shape    thumb-index aperture, index-pinky spread, fingertip-wrist distances
# all           every lever above together
# trailing      center, scale, mask, velocity, hand_shape and the last 0.67 s: grip maxima, wrist paths (cube size)
# all_geometry  all, and hand_geometry: fingertip distances in palm lengths
# trailing_geometry  trailing, and hand_geometry (its maxima in the window too)
# Validation: 12 recordings of the training participants per fold (the kept epoch is the best on their loss).
# benchmarks/ablation_preprocess.py runs the same cells without MLflow, a fold at a time.
name: preprocess_rtg
models: [mstcn]
features: [2d_hands]
splits: [operator]
repeats: 3
variants:
  raw:          {n_val: 12, causal: true, preprocess: []}
  center_scale: {n_val: 12, causal: true, preprocess: [center:neck, scale:shoulders]}
  mask:         {n_val: 12, causal: true, preprocess: [missing_mask, carry_forward]}
  velocity:     {n_val: 12, causal: true, preprocess: [velocity]}
  bones:        {n_val: 12, causal: true, preprocess: [bones]}
  hand_shape:   {n_val: 12, causal: true, preprocess: [hand_shape]}
  all:
    n_val: 12
    causal: true
    preprocess: [center:neck, scale:shoulders, missing_mask, carry_forward, velocity, bones, hand_shape]
  trailing:
    n_val: 12
    causal: true
    preprocess: [center:neck, scale:shoulders, missing_mask, carry_forward, velocity, hand_shape, trailing]
  all_geometry:
    n_val: 12
    causal: true
    preprocess: [center:neck, scale:shoulders, missing_mask, carry_forward, velocity, bones, hand_shape, hand_geometry]
  trailing_geometry:
    n_val: 12
    causal: true
    preprocess: [center:neck, scale:shoulders, missing_mask, carry_forward, velocity, hand_shape, hand_geometry, trailing]
