"""`sarl console`: a person steers the VLA, records demonstrations and labels episodes from a web page."""
