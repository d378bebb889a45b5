"""Map persistence and the hand-revision layer."""
