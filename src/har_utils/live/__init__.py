"""Live recognition: streaming models, the prediction stream, the live runner."""
