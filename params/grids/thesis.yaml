# The thesis's ablation (Tables 6.11 and 6.12): four feature sets x four models on the
# thesis split (1 test, 2 validation recordings), plus the MS-TCN as a fifth row (not in the
# thesis; har_utils.tcn). The 3S-LSTM is skipped on "2d" (one group).
# Every cell is trained with 3 weight seeds on the same split: tables show mean ± std (one test
# recording is exactly where a single run says least).
name: thesis
models: [fnn, lstm1s, lstm3s, tslstm, mstcn]
features: [2d, 3d, 2d_obj, all]
splits: [thesis]
repeats: 3
