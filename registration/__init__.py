"""Registration: marker tracking in the colour cameras and dense template registration."""
