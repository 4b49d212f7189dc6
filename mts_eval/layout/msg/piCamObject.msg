uint8 nObjects
float64[] centre_x
float64[] centre_y
float64[] pixel_size
