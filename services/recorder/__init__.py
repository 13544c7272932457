"""Records every key of a vehicle to an MCAP file that Foxglove opens with named fields."""
