"""Real robot logs -> occupancy grid, Voronoi graph, route, measurement log with truth.

``process_log(LOG, OUT_DIR)`` runs it all (docs/robot-logs.md); the stages are
``carmen.read_carmen`` / ``rosbag.read_bag`` (-> ``Recording``), ``grid.build_grid`` and
``grid.write_map``, ``topo_slam.maps.build_gvg``, ``route.match_route``,
``measure.measurement_log`` and ``measure.estimate_noise``; ``track.track_truth`` runs
the tracker and follows the true map.
"""

from topo_slam.robot.pipeline import process_log, read_recording
from topo_slam.robot.recording import Recording

__all__ = ["Recording", "process_log", "read_recording"]
