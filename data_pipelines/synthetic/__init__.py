"""The built-in synthetic roads: scenes, ray casting, rendering, the TFDS builder, the source."""
