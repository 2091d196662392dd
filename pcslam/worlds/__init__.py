"""pcslam.worlds"""
