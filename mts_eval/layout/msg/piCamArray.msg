Header header
uint8 nCameras
piCamObject[] piCamObjects
