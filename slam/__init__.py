"""EKF-SLAM with 2-D point landmarks, data associators (known, NN, JCBB, LSDA), evaluation.

Depends only on numpy, scipy and filterpy; does no I/O.
"""
