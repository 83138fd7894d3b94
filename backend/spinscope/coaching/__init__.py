"""What a coach reads off a result: confidence in words, session summaries."""
