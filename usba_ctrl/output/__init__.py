"""What the tool writes: rerun recordings, figures and atomic file writes."""
