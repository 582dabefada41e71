"""Map file formats other than the native netCDF (:mod:`cliffmap.map`): the XML of the MATLAB
code and ROS ``cliffmap_ros`` (:mod:`~cliffmap.io.maps.xml`), the CSV of CLiFF-LHMP
(:mod:`~cliffmap.io.maps.csv`) and a self-contained interactive HTML page
(:mod:`~cliffmap.io.maps.html`)."""
