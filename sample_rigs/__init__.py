"""Sample rigs: a synthetic talker and rendered stereo capture rigs with exact ground truth."""
