"""Real robot logs -> grid, Voronoi graph, route and a measurement log with ground truth."""
