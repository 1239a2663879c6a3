# The thesis's own test frame accuracies (%), transcribed from its ablation study (§6.3):
#   ech: Table 6.11 "Classification accuracy for the elevator cabin hangar assembly task ..."
#   ccd: Table 6.12 "Classification accuracy for the control cabinet door assembly task ..."
# Source: the thesis text in ../shared/seed/000_8a514a7da83dc599.txt (a text extract without page
# numbers; the two tables are at its lines 1287-1305).
#
# They were measured on the THESIS'S OWN Kinect v2 recordings (one test recording per task), with
# its protocol (window label = the window's majority label, final-epoch weights): figures that show
# them beside this project's numbers label them as the thesis's, on its data. Not comparable one to
# one with a simulated dataset.
#
# Columns: the thesis's "2D", "3D", "2D+Objects", "3D+Objects" are our feature sets 2d, 3d, 2d_obj,
# all. 3S-LSTM on 2D alone was not trained (null: it needs two modalities).
#
# The thesis contradicts itself (prose "out of N test frames, k are classified ..." against the
# percentage next to it and against the table; k / N recomputed here):
#   CCD FNN (§6.2.1.2): 1462 / 1849 = 79.07 %, prose says 79.06 %, Table 6.12 says 72.09 %.
#   CCD 1S-LSTM (§6.2.2.2): 1548 / 1849 = 83.72 %, prose says 80.54 %, Table 6.12 says 83.61 %.
#   CCD 3S-LSTM (§6.2.3.2): 1626 / 1849 = 87.94 %, prose and Table 6.12 say 88.56 %.
#   ECH 3S-LSTM (§6.1.3.2): 1018 / 1347 = 75.58 %, prose and Table 6.11 say 75.68 %.
# The others agree to rounding (ECH FNN 885/1347, 1S-LSTM 960/1347, TS-LSTM 930/1347; CCD TS-LSTM
# 1564/1849). We transcribe the TABLES, which the thesis's discussion quotes.
ech:
  source: "Table 6.11, §6.3"
  test_frames: 1347
  accuracy:
    fnn:    {2d: 47.51, 3d: 55.60, 2d_obj: 57.98, all: 65.70}
    lstm1s: {2d: 53.31, 3d: 56.27, 2d_obj: 68.59, all: 71.26}
    lstm3s: {2d: null,  3d: 64.23, 2d_obj: 66.94, all: 75.68}
    tslstm: {2d: 60.13, 3d: 62.73, 2d_obj: 66.81, all: 69.04}
ccd:
  source: "Table 6.12, §6.3"
  test_frames: 1849
  accuracy:
    fnn:    {2d: 65.06, 3d: 70.57, 2d_obj: 71.33, all: 72.09}   # prose: 1462/1849 = 79.07 % (see above)
    lstm1s: {2d: 80.17, 3d: 80.98, 2d_obj: 82.24, all: 83.61}   # prose: 1548/1849 = 83.72 %, "80.54 %"
    lstm3s: {2d: null,  3d: 80.46, 2d_obj: 82.32, all: 88.56}   # prose: 1626/1849 = 87.94 %
    tslstm: {2d: 80.53, 3d: 82.09, 2d_obj: 83.45, all: 84.58}
