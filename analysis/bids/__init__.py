"""Motion-BIDS: the layout of our sessions as BIDS, the export and the official validator."""
