"""The models: few-shot detector, visual servo control and its learning, depth from motion and
detection, grasp planning. Pure computation on boxes, poses and images; imports only drivers/'s
atomic file writer and config base."""
