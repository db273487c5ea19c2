"""LiDAR geometry that both training and extraction use: range images of a sweep and the
free space its rays passed through. Below `splatlabel.train` and `splatlabel.extract`, which both
import it; it imports neither."""
