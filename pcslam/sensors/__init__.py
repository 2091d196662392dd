"""pcslam.sensors"""
