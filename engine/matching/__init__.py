"""Image matching with precision (Förstner Part IV): least squares matching of two patches with an
honest covariance (``lsm``), its precision potential (``precision``), patch interpolation,
gradients and noise (``patches``); triplet closure (``triplet``), local affinity of a
homography (``affinity``), surface slope (``slope``) and filter noise factors (``filters``)."""
