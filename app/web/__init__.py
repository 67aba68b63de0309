"""The GTA Studio web app (viser): scenes, annotation, heatmaps, grounding, preview."""
