"""What a run leaves and says: result files, plots and progress."""
