"""pcslam.simulate"""
