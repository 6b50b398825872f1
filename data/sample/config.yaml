# railnav sim: scenario 'sample', seed 1
# KF-GINS-style configuration; railnav extension keys follow the imunoise block.
imupath: "imu.txt"
gnsspath: "gnss.txt"
outputpath: "./out"
truthpath: "truth.nav"  # reference for accuracy figures
imudatalen: 7
imudatarate: 200
starttime: 356400.000
endtime: 356527.330
initpos: [ 30.528012884071, 114.356381548298, 21.974786 ]  # deg, deg, m (IMU centre)
initvel: [ 0.000000, 0.000000, -0.000000 ]  # m/s NED
initatt: [ 0.107946098, -0.015889543, 118.328205947 ]  # deg roll, pitch, yaw
initgyrbias: [ 0.0, 0.0, 0.0 ]  # deg/h
initaccbias: [ 0.0, 0.0, 0.0 ]  # mGal
initgyrscale: [ 0.0, 0.0, 0.0 ]  # ppm
initaccscale: [ 0.0, 0.0, 0.0 ]  # ppm
initposstd: [ 0.02, 0.02, 0.03 ]  # m
initvelstd: [ 0.01, 0.01, 0.01 ]  # m/s
initattstd: [ 0.01, 0.01, 0.05 ]  # deg
initbgstd: [ 0.014142, 0.014142, 0.014142 ]  # deg/h
initbastd: [ 13.868697, 13.868697, 13.868697 ]  # mGal
initsgstd: [ 10.000, 10.000, 10.000 ]  # ppm
initsastd: [ 10.000, 10.000, 10.000 ]  # ppm
imunoise:
  arw: [ 0.002, 0.002, 0.002 ]  # deg/sqrt(h)
  vrw: [ 0.005, 0.005, 0.005 ]  # m/s/sqrt(h)
  gbstd: [ 0.01, 0.01, 0.01 ]  # deg/h
  abstd: [ 9.806650, 9.806650, 9.806650 ]  # mGal
  gsstd: [ 10, 10, 10 ]  # ppm
  asstd: [ 10, 10, 10 ]  # ppm
  corrtime: 1  # h
antlever: [ 0.0500, 0.1200, -0.5500 ]  # m, IMU -> GNSS antenna, body FRD
# railnav extensions
mode: nhc
wheellever: [ 0.0800, -0.3500, 0.4200 ]  # m, IMU -> rail contact point, body FRD
installangle: [ 0.1200, -0.2500, 0.3500 ]  # deg, IMU body w.r.t. trolley frame (roll, pitch, yaw)
# the simulated body motion's RMS NHC violation at the contact point at 3 m/s:
# [ 0.001738, 0.000815 ] m/s (lateral, vertical); nhcstd below is tighter on purpose
# (the filter default; the consistent alternative and its cost: docs/nav.md, Consistency)
nhcstd: [ 0.001, 0.0005 ]  # m/s, lateral and vertical
nhcrate: 20  # Hz
gpsweek: 2345
odopath: "odo.txt"
odostd: 0.0200
gnssvel: false
smoother: rts
fixedlag: 300  # s (the default)
