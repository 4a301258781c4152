"""Solutions of the classroom exercises (keep these away from students until they have tried)."""
