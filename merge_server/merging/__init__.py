"""Map merging, pure (numpy + OpenCV, no I/O): features and the Hough estimator propose
where one robot's map sits in another's, ``verify`` checks each hypothesis on the overlap,
``graph`` places every robot over the verified edges and ``fuse`` sums the placed grids;
``engine`` keeps all of it incrementally for the server's whole life."""
