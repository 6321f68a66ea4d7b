"""AgileX Scout-Mini over CAN (protocol V2): ``codec`` (DBC + cantools), ``protocol`` (the driver stage),
``driver`` (the live I/O wrapper), ``bus`` (bus factory, lock-step stepping), ``odometry``, ``canlog``, ``config``."""
