"""pcslam.datasets"""
