"""Physically based dataset: spectra, conditions, light, camera, texture, patches, splits."""
