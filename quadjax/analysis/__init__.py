"""Results as labelled datasets, analysed after the run: success criterion, summaries."""
