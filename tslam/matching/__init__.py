"""2-D scan matching: whisker submaps and laser scans alike, as plain numpy over point sets.

- :mod:`~tslam.matching.field`: :class:`Reference`, the likelihood field, k-d tree and normals
  of a reference point set; :func:`voxel_downsample`.
- :mod:`~tslam.matching.correlative`: :func:`correlative_search`, the exact branch-and-bound
  search of a window of poses (:class:`SearchOptions`), and the window's sampled information.
- :mod:`~tslam.matching.icp`: one ICP result (:class:`IcpResult`); ``icp.icp`` against a
  reference, :func:`icp_to_submap` for a scan against a rolling submap.
- :mod:`~tslam.matching.registration`: :func:`match` (search, ICP, information) and its
  :class:`MatchResult`, set by :class:`SearchOptions`, :class:`IcpOptions` and
  :class:`InformationOptions`.
- :mod:`~tslam.matching.scan_odometry`: :class:`ScanOdometry`, each laser step's odometry
  refined by scan-to-submap ICP (the laser back-ends' odometry).

A pose ``(x, y, theta)`` here maps source points into the reference frame:
``q = R(theta) p + (x, y)``, i.e. it is the pose of the source frame in the reference frame.
"""

from tslam.matching.correlative import SearchOptions, SearchResult, correlative_search
from tslam.matching.field import Reference, voxel_downsample
from tslam.matching.icp import IcpResult, icp_to_submap
from tslam.matching.registration import (
    IcpOptions,
    InformationOptions,
    MatchResult,
    match,
    runner_up_is_shoulder,
)

__all__ = [
    "IcpOptions",
    "IcpResult",
    "InformationOptions",
    "MatchResult",
    "Reference",
    "SearchOptions",
    "SearchResult",
    "correlative_search",
    "icp_to_submap",
    "match",
    "runner_up_is_shoulder",
    "voxel_downsample",
]
