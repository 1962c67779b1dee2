"""Pictures, videos, plots and the pick page: what a person looks at (draws from data, never trains)."""
