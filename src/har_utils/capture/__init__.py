"""Camera frames to disk: sources per SDK, the crash-safe recording format, recording a source."""
