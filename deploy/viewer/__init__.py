"""`mrmap view`: a live viewer of the fleet (built-in page, Foxglove server, MCAP recording)."""
