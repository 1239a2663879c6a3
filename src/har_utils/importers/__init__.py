"""Other tools' output to a har_utils dataset: OpenPose JSON, the MS-TCN (TAS) layout, COCO-18 CSV."""
