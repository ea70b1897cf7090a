"""Several persons at once: which sensor body belongs to whom, and person ids over time.

kinectd.persons.association assigns one frame set's bodies (world frame) to persons;
kinectd.persons.tracks keeps the persons as tracks with stable ids, "entered" and "left"
events. Both are pure: no clock, no threads, no I/O.
"""
