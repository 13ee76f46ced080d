"""Recordings a user can run with no download (the simulator's scenes) and a catalogue of public
recordings (TUM RGB-D dynamic sequences, 7-Scenes) that can be fetched by name."""
