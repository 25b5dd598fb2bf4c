"""From the design to the operations desk: the command table with UTC times and quaternions, commands rounded to the
spacecraft's resolution, the CCSDS attitude ephemeris, the corrections to upload."""
