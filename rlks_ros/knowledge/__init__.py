"""Source knowledge of the prosthesis: fits (`prosthesis`) and where it comes from (`sources`:
files and recorded sessions). ROS messages are read from bags; no simulator is imported."""
