Header header
uint8 nCameras
float64[] centre_x
float64[] centre_y
float64 ref_pixel_size
float64[] pixel_sizes
float64[] pixel_sizes_unfiltered
