"""Where runs live: run files, their folders and the runs index."""
