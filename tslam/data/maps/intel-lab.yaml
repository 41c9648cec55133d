image: intel-lab.pgm
resolution: 0.05
origin: [-13.533571740604529, -23.723831895661007, 0.0]
negate: 0
occupied_thresh: 0.65
free_thresh: 0.196
tslam_start: [0.0, 0.0, 0.0]
tslam_odometry: {model: motion}
