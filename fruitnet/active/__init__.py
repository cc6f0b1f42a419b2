"""Active perception (seed 000): orchard simulator, next-best-view grid dataset, direction model
and closed-loop evaluation."""
