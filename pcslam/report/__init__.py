"""pcslam.report"""
